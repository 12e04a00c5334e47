# The paper's formulas exactly (docs/method/features.md): kinks and step gate as written, c z^2
# subtracted from the squared gap, phi_pz / phi_fz as in the paper. With small c_p, c_f (the
# paper gives no value; the subtraction overflows at crawling speeds where c z^2 exceeds the
# squared gap, as it does at the default 3e5).
form: paper
z_shrink: subtract
z_features: paper
c_p: 2.0e4
c_f: 2.0e4
