# Feature hyperparameters shared by every reward (SPEC 5, swept in SPEC 9); metres, seconds.
# unpred.reward.features.FeatureConfig explains each default.
_target_: unpred.reward.features.FeatureConfig
t_p: 1.0            # s: a gap of t_p * v to a preceding car scores exp(-1)
t_f: 1.0            # s: the same for the target-lane follower at its own speed
c: 1.0              # 1/rad: decay of h1 with the angle off the heading
c_p: 20000.0        # m^2 per m^2 of z^2: z = 0.05 m takes 50 m^2 off the squared gap to a
                    # preceding car, z = 0.2 m 800 m^2 (a 28 m gap looks like contact)
c_f: 20000.0        # the same for the target-lane follower
speed_floor: 0.5    # m/s, floor of the speeds in the denominators
form: smooth        # smooth | paper (step gate, |a|, |d| exactly as written)
eps_distance: 0.1   # m, smoothing of |d| (smooth form)
eps_angle: 0.05     # rad, smoothing of |a| (smooth form)
gate_width: 0.1     # rad, width of the logistic gate at |a| = pi/2 (smooth form)
eps_gap2: 1.0       # m^2, soft floor at 0 of the squared gap minus c z^2 (smooth form)
