# Ball colour model (ballbal train-ball): Gaussian in normalized rg chromaticity.
# Learned by `ballbal train-ball --bayer` from 8 rendered views (the virtual rig's two cameras,
# brightness 0.7..1.3) of a blue gymnastic ball, BGR albedo (0.72, 0.36, 0.12).
format: ballbal-colour-model
version: 1
ball: gymnastic
mean_rg:
- 0.10046363768285498
- 0.29979749545769807
cov_rg:
- - 3.26602942706982e-05
  - -1.2250292163069397e-05
- - -1.2250292163069397e-05
  - 2.8604583514826663e-05
max_mahalanobis: 4.39211816845793
min_intensity_dn: 12.0
report:
  auc: 1.0
  true_positive_rate: 0.9896512532152898
  false_positive_rate: 0.0
