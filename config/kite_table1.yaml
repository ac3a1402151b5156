# The paper's Table 1 kite, for kite_ros.model.load_params (`kite_params_file`). SI units.
# These are also the KiteParams defaults; the aerodynamic model is the calibrated flat plate.
kite:
  m: 0.3        # kg, mass
  c: 0.8        # m, chord
  A: 0.48       # m², area
  r_g: 0.19     # m, radius of gyration (I_y = m r_g²)
  r: 1.0        # m, bridle length, Q to the centre of mass
  l: 100.0      # m, main line
  x_com: 0.4    # m, centre of mass from the leading edge
  rho: 1.225    # kg/m³, air density
  g: 9.8        # m/s²
