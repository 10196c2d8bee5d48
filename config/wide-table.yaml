# A 1.2 x 0.6 m over-bed table with objects to both ends (issue 21): wider than one frame of
# the wrist camera, so the run takes further views and fuses them (docs/multiview.md). The
# arm as on the mobile base. Laid over config/default.yaml.
#   uvd run --config config/wide-table.yaml --dry-run            (--views 1: one frame)
run:
  site: ward-3
  robot_name: mobile-02
  prompt: white table
  capture:
    look_from_m: [0.35, 0.0, 0.80]
    look_at_m: [0.85, 0.0, 0.0]
    multi_view: true
    max_views: 4
  arming_delay_s: 8.0
  max_lamp_on_s: 900.0

robot:
  presence_inputs: [1]
  warning_output: 1

planning:
  obstacles:
    - {name: mobile base, size_m: [0.80, 0.60, 0.45], center_m: [-0.15, 0.0, -0.32]}
    - {name: floor, size_m: [3.0, 3.0, 0.05], center_m: [0.5, 0.0, -0.75]}

sim:
  scene:
    kind: wide table            # drivers/sim_scenes.py: 0.6 deep x 1.2 wide, near edge at x = 0.5 m
