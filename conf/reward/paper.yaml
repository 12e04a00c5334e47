# The rewards learned and compared (docs/method/features.md, 8): each maps a name to its features and the source
# of the z that phi_pz / phi_fz read (unpred.unpredictability.sources): observed | before_start |
# sigma | shuffled | stratified | noise.
# baseline (theta_w in R^5_{>=0}) and unpredictability (theta_w+ in R^7_{>=0}) are the paper's;
# the others are controls, each compared with both in the results tables. Drop one with
# e.g. `~reward.models.placebo_noise`.
models:
  baseline:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f]
  unpredictability:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: observed            # the predictor's recent error (predictor.z.measure)
  unpredictability_before_start:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: before_start        # the same measure over a window ending at the scenario start, held
  placebo_shuffled:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: shuffled            # whole z series given to other neighbours and scenarios
  placebo_stratified:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: stratified          # z series shuffled within strata of slot, speed, gap and period
  placebo_noise:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: noise               # independent draws from the distribution of the observed z
  sigma:
    features: [phi_d, phi_v, phi_a, phi_p, phi_f, phi_pz, phi_fz]
    z: sigma               # the predictor's own predicted standard deviation
