# Ray-distributed A3C with the valid loss and imitation (the paper's Sec. V).
defaults:
  - base_a3c
