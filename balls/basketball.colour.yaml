# Ball colour model (ballbal train-ball): Gaussian in normalized rg chromaticity.
format: ballbal-colour-model
version: 1
ball: basketball
mean_rg:
- 0.6495033222749008
- 0.26658140704785627
cov_rg:
- - 4.117905978480803e-05
  - -1.798808699583168e-05
- - -1.798808699583168e-05
  - 2.996879686586346e-05
max_mahalanobis: 4.398291934526185
min_intensity_dn: 12.0
report:
  auc: 1.0
  true_positive_rate: 0.9908991270990724
  false_positive_rate: 0.0
