# The wide training distribution (l_xy 10 mm, l_psi 15 deg): every test case of Table 3.2 lies inside it,
# so the test cases measure fit, not robustness. The thesis protocol (`env=train`, 2 mm / 3 deg) is the default.
defaults:
  - train
  - _self_
l_xy_mm: 10.0
l_psi_deg: 15.0
