# The paper's network (as the original implementation): 128 conv channels, hidden/LSTM 512,
# goal FC 12; 3,634,852 parameters on the 11 PRIMAL2 maps (about 14.5 MB of float32).
defaults:
  - base_policy
name: primal2_paper
conv_channels: 128
hidden: 512
goal_fc: 12
