# Tables and plots of every results.jsonl under a folder: python -m primal2 task=report path=DIR
defaults:
  - base_report
