# Parameters of the controller node (`kite-controller --ros-args --params-file config/controller.yaml`):
# the paper's open-loop law (section 6) on the onboard anemometer's /wind.
controller:
  ros__parameters:
    kite_params_file: ""          # must describe the same kite as the simulator's
    law: open_loop                # open_loop | pid | lqr | package.module:Class (a user's law)
    # r_min: 0.7                  # m: set both to make r a control (the simulator's reel_enabled)
    # r_max: 1.3
    rate_hz: 20.0                 # Hz, on the node clock (sim time with use_sim_time)
    # altitude_setpoint: 95.0     # m, height of Q (l·sinΓ); unset = the equilibrium at 55°, 7 m/s
    delta_min_deg: 20.0           # the motor's range, deg: keep it within the simulator's
    delta_max_deg: 80.0
    wind_timeout_s: 1.0           # s: older wind is stale, the last command is held
    lockstep: false               # answer every /clock tick (needs use_sim_time: true)
    lockstep_wind_period_s: 0.0   # lockstep: wait for a wind sample stamped after tick - this
