# The paper's formulas exactly (docs/method/features.md): kinks and step gate as written, c z^2
# subtracted from the squared gap, phi_pz / phi_fz as in the paper. Use with small c_p, c_f (the
# subtraction overflows at crawling speeds where c z^2 exceeds the squared gap).
form: paper
z_shrink: subtract
z_features: paper
