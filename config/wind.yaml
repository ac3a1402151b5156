# Parameters of the wind node (`kite-wind --ros-args --params-file config/wind.yaml`).
# `profile` picks the wind profile; only the fields of that profile are read (see
# kite_ros.wind.profile_fields). Units: m/s, s, Hz; times run from the node's start, or from its
# first /clock reading with use_sim_time.
wind:
  ros__parameters:
    profile: constant   # constant | step | ramp | gust | sinusoid | turbulence | csv
    speed: 7.0          # constant
    # step:       before, after, t_step
    # ramp:       start, end, t_start, duration
    # gust:       base, amplitude, t_start, duration      (1-cosine)
    # sinusoid:   mean, amplitude, period, phase (rad)
    # turbulence: mean, intensity (sigma_u), length_scale (L_u, m), spectrum (dryden |
    #             von_karman), seed, duration (synthesis period), f_max (Hz)
    # csv:        csv_path (columns t, speed)
    rate_hz: 20.0       # publish rate
    noise_std: 0.0      # anemometer noise, m/s
    noise_seed: 0
