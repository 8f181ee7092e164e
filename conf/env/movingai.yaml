# A moving.ai map: env.map=PATH.map, optionally env.scen=PATH.scen.
defaults:
  - base_movingai
