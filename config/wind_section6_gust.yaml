# The gust of the paper's section 6 for the wind node (`--params-file`): W0 = 7 m/s, rising to
# 7.5 m/s at t = 30 s. The paper's Fig. 11 is not numeric: the 5 s linear rise is an assumption.
# kite_ros.wind.section6_gust() is the same profile.
wind:
  ros__parameters:
    profile: ramp
    start: 7.0      # m/s
    end: 7.5        # m/s
    t_start: 30.0   # s since the node started (or since its first /clock reading)
    duration: 5.0   # s, rise time (assumed)
