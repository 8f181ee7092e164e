# ODrM* as the expert, with the paper's imitation inflation (epsilon = 2), replanned on every
# arrival through the lifelong driver.
defaults:
  - base_odrmstar
inflation: 2.0
