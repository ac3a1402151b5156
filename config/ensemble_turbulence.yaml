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
task_size: 1000         # runs per task: ~60 MB of winds a task, no trajectories kept; the laws'
                        # numpy updates cost per call, so bigger tasks fly faster (README)
setpoint: 94.27         # m: the design kite's equilibrium at 45° in 7 m/s; the laws hold it
                        # from 6.7 to 8.1 m/s (their tables), the turbulence takes W0 beyond
delta0_deg: 45.0
delta_range_deg: [20.0, 80.0]
r_range: [0.7, 1.3]     # m
rate_hz: 20.0
map: [wind.mean, wind.turbulence.intensity]
wind:
  mean: {grid: [7.0, 7.2, 7.4, 7.6]}       # m/s
  turbulence:
    intensity: {grid: [0.1, 0.2, 0.3, 0.4]}     # m/s, sigma_u
    length_scale: 150.0 # m, MIL-F-8785C at about 30 m
    spectrum: dryden
    f_max: 0.5          # Hz: about 1 % of the Dryden variance lies above
    period: 600.0       # s: misses 2 L_u/(W0 T) ≈ 7 % of it at the low end; 300 components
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
