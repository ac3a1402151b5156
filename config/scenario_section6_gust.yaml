# The paper's section-6 gust scenario for the simulator and the controller; the wind node takes
# config/wind_section6_gust.yaml (7 m/s rising to 7.5 m/s at t = 30 s). Use both files:
#   kite-wind       --ros-args --params-file config/wind_section6_gust.yaml -p use_sim_time:=true -p rate_hz:=50.0
#   kite-controller --ros-args --params-file config/scenario_section6_gust.yaml
#   kite-simulator  --ros-args --params-file config/scenario_section6_gust.yaml
# The run is in lockstep on the simulator's sim clock: reproducible, as fast as the nodes answer.
# The bridle range is the paper's: the law saturates between 55° and 38.5° for this gust.
simulator:
  ros__parameters:
    kite_params_file: ""
    initial_delta_deg: 55.0
    wind_speed: 7.0
    physics_dt: 0.01
    publish_rate_hz: 50.0
    clock_mode: sim
    real_time_factor: 0.0
    lockstep: true
    lockstep_command: true
    lockstep_wind_period_s: 0.02   # the wind node at 50 Hz: one sample per period
    lockstep_timeout_s: 5.0
    delta_min_deg: 38.5
    delta_max_deg: 55.0
controller:
  ros__parameters:
    use_sim_time: true
    lockstep: true
    lockstep_wind_period_s: 0.02
    delta_min_deg: 38.5
    delta_max_deg: 55.0
