"""The Python reference controllers: the paper's three adaptive laws (lee_khalil, craig, ekf),
the baselines, and their shared sampled-data step machinery (base). Each paper equation has
its one Python place here; docs/equations.md lists them."""
