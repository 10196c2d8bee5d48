# A hospital bed's side rail, 2 m long, in front of the arm on its mobile base (issue 21): the
# wrist camera sees about half of it from the capture pose, so the run takes further views
# along it and fuses them (docs/multiview.md). Laid over config/default.yaml.
#   uvd run --config config/bed-rail.yaml --dry-run              (--views 1: one frame)
run:
  site: ward-3
  robot_name: mobile-03
  prompt: railing
  capture:
    look_from_m: [0.30, 0.0, 0.65]
    look_at_m: [0.66, 0.0, -0.05]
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
    - {name: floor, size_m: [3.0, 3.0, 0.05], center_m: [0.5, 0.0, -0.60]}

sim:
  scene:
    kind: bed side rail         # drivers/sim_scenes.py: x = 0.62 m, top bar 50 mm above the base
