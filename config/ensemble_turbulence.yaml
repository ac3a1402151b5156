# 10,000 turbulent flights: Dryden turbulence (each run its own phases) on a steady wind,
# a kite within ±10 % of the design kite, noisy and late sensors. P(success) is mapped over
# the mean wind W0 and the turbulence intensity σ_u.
# kite-analyze ensemble --spec config/ensemble_turbulence.yaml --out figures/ensemble_turbulence
name: turbulence
runs: 10000
seed: 10
duration: 60.0          # s
settle_time: 10.0       # s
laws: [pid, lqr]
task_size: 250          # runs per task: ~12 MB of winds per task, no trajectories kept
setpoint: null          # m: the design kite's equilibrium at delta0_deg in 8 m/s (mid-grid)
delta0_deg: 45.0
delta_range_deg: [20.0, 80.0]
r_range: [0.7, 1.3]     # m
rate_hz: 20.0
map: [wind.mean, wind.turbulence.intensity]
wind:
  mean: {grid: [7.5, 8.0, 8.5, 9.0]}       # m/s
  turbulence:
    intensity: {grid: [0.25, 0.5, 0.75, 1.0]}   # m/s, sigma_u
    length_scale: 150.0 # m, MIL-F-8785C at about 30 m
    spectrum: dryden
    f_max: 1.0          # Hz: the pitch mode is at 1.7 Hz, the kite barely feels more
    period: 120.0       # s: 120 components a run
kite_errors:
  cn_alpha: {uniform: [-0.1, 0.1]}
  mass: {uniform: [-0.1, 0.1]}
  xcop: {uniform: [-0.1, 0.1]}
  r_g: {uniform: [-0.1, 0.1]}
sensors:
  wind_noise: {uniform: [0.0, 0.1]}   # m/s
  lag: {uniform: [0.0, 0.1]}          # s
success:
  peak_error: 2.0       # m
  final_error: 1.0      # m
