# Ball colour model (ballbal train-ball): Gaussian in normalized rg chromaticity.
format: ballbal-colour-model
version: 1
ball: basketball
mean_rg:
- 0.649558383478975
- 0.2665536903421099
cov_rg:
- - 4.2275943369478764e-05
  - -1.8417329805444494e-05
- - -1.8417329805444494e-05
  - 3.053788643919928e-05
max_mahalanobis: 4.400747275993492
min_intensity_dn: 12.0
report:
  auc: 1.0
  true_positive_rate: 0.9911144165655459
  false_positive_rate: 0.0
