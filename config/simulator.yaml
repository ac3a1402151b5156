# Parameters of the simulator node (`kite-simulator --ros-args --params-file config/simulator.yaml`).
# Degrees where a person types an angle; every topic carries SI units and radians.
simulator:
  ros__parameters:
    kite_params_file: ""          # YAML for kite_ros.model.load_params; "" = the paper's Table 1
    initial_delta_deg: 55.0       # initial bridle angle and motor command, deg
    # initial_state: [1.25, 0.0, 0.14, 0.0]   # [Γ, Γ̇, θ, θ̇] rad, rad/s; unset = equilibrium
    wind_speed: 7.0               # m/s: before the first /wind message, and the fallback
    wind_timeout_s: 1.0           # s (sim time): a wind message older than this is stale; 0 = never
    stale_wind: hold              # hold (the last wind) | fallback (to wind_speed)
    physics_dt: 0.01              # s, RK4 step
    publish_rate_hz: 50.0         # Hz, a whole number of physics steps per period
    marker_rate_hz: 10.0          # Hz (sim time), /markers
    clock_mode: wall              # wall (real time) | sim (publish /clock)
    real_time_factor: 0.0         # sim mode: sim s per wall s; 0 = as fast as possible
    sim_start_time_s: 1.0         # sim mode: sim time of the initial state, s
    end_time_s: 0.0               # s of sim time after the initial state, then hold; 0 = no end
    lockstep: false               # sim mode: wait for answers before each period
    lockstep_command: true        # lockstep: wait for bridle_angle_cmd/stamped at/after t
    lockstep_wind_period_s: 0.0   # lockstep: wait for a wind sample stamped after t - this; 0 = no
    lockstep_start_delay_s: 0.5   # lockstep: wall s from seeing the answering nodes to the first tick
    lockstep_timeout_s: 1.0       # lockstep: longest wait (wall s), then go on and say so
    motor_natural_frequency: 25.0 # rad/s, bridle servo
    motor_damping: 0.9
    motor_rate_limit_deg_s: 60.0  # deg/s
    motor_accel_limit_deg_s2: 1800.0  # deg/s²
    delta_min_deg: 20.0           # motor end stops, deg
    delta_max_deg: 80.0
    reel_enabled: false           # true: r moves with bridle_length_cmd within r_min..r_max
    r_min: 0.7                    # m, reel end stops
    r_max: 1.3
    reel_natural_frequency: 15.0  # rad/s, reel servo
    reel_damping: 0.9
    reel_rate_limit: 0.5          # m/s
    reel_accel_limit: 5.0         # m/s²
    sensor_noise_line_angle: 0.0  # rad, σ on Γ (joint_states, line_angle); 0 = true
    sensor_noise_line_angle_rate: 0.0  # rad/s, σ on Γ̇
    sensor_noise_pitch: 0.0       # rad, σ on θ
    sensor_noise_pitch_rate: 0.0  # rad/s, σ on θ̇
    sensor_seed: 0
    sensor_latency_s: 0.0         # s, on joint_states, line_angle, altitude (whole periods)
