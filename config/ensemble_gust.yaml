# 1,000 flights of the paper's section-6 gust (W0 = 7 m/s rising to 7.5 m/s at t = 30 s over
# 5 s, the rise assumed as in config/wind_section6_gust.yaml) by a kite within ±20 % of the
# design kite in C_Nα, mass, centre of pressure and r_g, the laws designed on Table 1.
# P(success) is mapped over the gust's size and the sensors' lag.
# kite-analyze ensemble --spec config/ensemble_gust.yaml --out figures/ensemble_gust
name: gust
runs: 1000
seed: 6
duration: 60.0          # s
settle_time: 20.0       # s: a perturbed kite starts off the setpoint; the gust comes at 30 s
laws: [pid, lqr]
task_size: 500          # runs per task (see README, Ensembles: speed)
setpoint: null          # m: the design kite's equilibrium at delta0_deg in 7 m/s
delta0_deg: 55.0
delta_range_deg: [20.0, 80.0]
r_range: [0.7, 1.3]     # m: r is a control
rate_hz: 20.0
map: [wind.gust.amplitude, sensors.lag]
wind:
  mean: 7.0             # m/s
  gust:
    shape: ramp
    amplitude: {grid: [0.25, 0.5, 0.75, 1.0]}   # m/s; 0.5 is the paper's
    start: 30.0         # s
    duration: 5.0       # s
kite_errors:            # relative: ±20 %
  cn_alpha: {uniform: [-0.2, 0.2]}
  mass: {uniform: [-0.2, 0.2]}
  xcop: {uniform: [-0.2, 0.2]}
  r_g: {uniform: [-0.2, 0.2]}
sensors:
  wind_noise: 0.02      # m/s, anemometer noise (std)
  lag: {grid: [0.0, 0.05, 0.1, 0.2]}    # s
success:
  peak_error: 1.0       # m, |Q - setpoint| after settle_time
  final_error: 0.1      # m, at the end
