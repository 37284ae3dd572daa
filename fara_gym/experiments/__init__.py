"""What every layer above the core needs to run and measure an episode and to write its
results: the episode loop (``rollout``), the metrics (``metrics``) and atomic files and
folder locks (``io``). It imports only the env core."""
