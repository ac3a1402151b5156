# A small ensemble for the tests (test/test_ensemble*.py): short gusty flights of a perturbed
# kite, swept over two fields so that the P(success) map has cells.
# kite-analyze ensemble --spec config/ensemble_smoke.yaml --out figures/ensemble_smoke
name: smoke
runs: 8
seed: 2026
duration: 4.0          # s
settle_time: 0.5       # s: the peak and RMS errors from then on
laws: [pid, lqr]
task_size: 3           # runs per task: several tasks, one of them short
delta0_deg: 45.0
r_range: null          # r is not a control
map: [wind.gust.amplitude, kite_errors.cn_alpha]
wind:
  mean: 7.0                          # m/s
  gust: {shape: ramp, amplitude: {grid: [0.3, 0.6]}, start: 1.0, duration: 2.0}
  turbulence: {intensity: 0.03, length_scale: 150.0, f_max: 1.0, period: 60.0}
kite_errors:
  cn_alpha: {grid: [-0.1, 0.1]}
  mass: {uniform: [-0.2, 0.2]}
  xcop: {uniform: [-0.1, 0.1]}
  r_g: {uniform: [-0.2, 0.2]}
sensors:
  wind_noise: 0.02               # m/s
  lag: {uniform: [0.0, 0.1]}     # s
success: {peak_error: 1.0, final_error: 0.5}
