# Decoding as the released code's validation did it: one best cell, no averaging, iterative PnP.
defaults:
  - paper
  - _self_

neighbourhood: false
selection: released
pnp_method: iterative
