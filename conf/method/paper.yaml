# @package _global_
# The paper's method exactly, whatever this version's defaults are (docs/configuration.md,
# "The paper's method"):  python train.py method=paper
# Each key below is the paper's value of an option this package added; leave one out with an
# override after it (e.g. `method=paper features.form=smooth`).
features:
  form: paper             # |d|, |a|, the step gate of h1 and max(|v|, floor) as written
  z_shrink: subtract      # |p - p_i|^2 - c z^2 (overflows where c z^2 exceeds the gap when crawling)
  z_features: paper       # phi_pz, phi_fz themselves, not their increments over phi_p, phi_f
  c_p: 2.0e4              # the paper gives no value; the subtracted gap overflows at the default 3e5
  c_f: 2.0e4
reward:
  label_z_m: 0.2          # the labels control (known-answer runs): c_p z^2 = 800 m^2 at c_p = 2e4
predictor:
  z:
    window: trailing      # z at step k from the motion up to k (can react to the lane change)
    track_edges: keep     # z also at steps whose smoothing window is cut by a track end
