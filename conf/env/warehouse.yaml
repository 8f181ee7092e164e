# A generated warehouse; the defaults rebuild moving.ai's warehouse-10-20-10-2-1 exactly.
defaults:
  - base_warehouse
