# Kiosk: the arm is fixed on a pedestal inside a cabinet; a tray-table top is brought in and
# set down in front of it; the door closes (interlock on digital input 0) and the run starts.
# The wrist camera looks down at the tray from above. Laid over config/default.yaml.
#   uvd run --config config/kiosk.yaml --dry-run
run:
  site: lobby
  robot_name: kiosk-01
  prompt: white table
  capture:
    look_from_m: [0.45, 0.0, 0.80]
    look_at_m: [0.78, 0.0, 0.0]
  arming_delay_s: 3.0           # the door is closed and interlocked: a short warning suffices
  max_lamp_on_s: 300.0          # one table needs about 50 s

robot:
  interlock_input: 0            # the cabinet door: high while closed
  warning_output: 1             # the cabinet's "in use" light

selection:                      # cleaning points 50 mm apart (the paper's 70 mm left 40% of this tray under
  voxel_target_m: 0.05          # the dose), the lamp kept 70 mm from objects as before (its disc's radius and
  buffer_m: 0.07                # 7.5 mm): free surface at D 60% -> 66%, objects 0.59 -> 0.39 D (docs/benchmarks.md)

planning:
  ordering: tsp                 # was zigzag: its rows, cut by the objects, were 27 strokes (EXECUTE 1.8x the lamp
                                # time); the tour is 4 (1.2x), lamp time 2% less (docs/benchmarks.md)
  obstacles:                    # the cabinet around the arm (base frame, metres)
    - {name: floor, size_m: [2.0, 2.0, 0.05], center_m: [0.4, 0.0, -0.80]}
    - {name: back wall, size_m: [0.05, 2.0, 1.8], center_m: [-0.45, 0.0, 0.1]}
    - {name: tray stand, size_m: [0.40, 0.40, 0.70], center_m: [0.78, 0.0, -0.40]}

sim:
  scene:                        # the tray-table top brought in: 0.45 x 0.55 m, top at the base's height
    table_size_m: [0.45, 0.55]
    table_center_m: [0.78, 0.0]
    table_top_z_m: 0.0
