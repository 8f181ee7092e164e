"""The Hydra configs of ``python -m primal2`` (the checkout's top-level ``conf/`` folder, installed as
this package and found through ``pkg://primal2.conf``). Only YAML files live here."""
