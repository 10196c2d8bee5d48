# Mobile base: the arm rides on a wheeled base parked beside a hospital over-bed table, the
# table's near edge 0.5 m in front of the arm (40 to 70 cm is the parking window). The wrist
# camera looks at the table from above the base. Laid over config/default.yaml.
#   uvd run --config config/mobile.yaml --dry-run
run:
  site: ward-3
  robot_name: mobile-01
  prompt: white table
  capture:
    look_from_m: [0.35, 0.0, 0.80]
    look_at_m: [0.85, 0.0, 0.0]
    multi_view: true            # the 1.2 m table is wider than one frame: up to 4 views, fused
    max_views: 4                # (docs/multiview.md; uvd run --views 1 for one frame)
  arming_delay_s: 8.0           # beside a bed: the exit delay of commercial UV robots, beacon on
  max_lamp_on_s: 600.0          # one table needs about 90 s
  max_replans: 3                # OMPL's time doubles each attempt (1, 2, 4, 8 s): the fused
                                # multi-view scene's approaches are harder; a fresh clone's
                                # loaded suite once found none in 1 + 2 s

robot:                          # no door: presence sensing instead
  presence_inputs: [1]          # a presence scanner / PIR: high while nobody is near
  warning_output: 1             # a beacon and beeper

planning:
  obstacles:                    # the base under the arm and the floor (base frame, metres)
    - {name: mobile base, size_m: [0.80, 0.60, 0.45], center_m: [-0.15, 0.0, -0.32]}  # top 95 mm under the base plane: the shoulder capsule (r 80 mm) reaches below it
    - {name: floor, size_m: [3.0, 3.0, 0.05], center_m: [0.5, 0.0, -0.75]}

sim:
  scene:                        # the over-bed table: 0.6 deep x 1.2 wide, near edge at x = 0.5 m
    table_size_m: [0.6, 1.2]
    table_center_m: [0.8, 0.0]
    table_top_z_m: 0.0
