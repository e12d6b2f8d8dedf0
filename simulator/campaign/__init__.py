"""Monte Carlo campaigns (paper section 3.2): sampled fleets planned and flown in-process,
counted as the paper counts, stored durably in SQLite, run on local processes or Dask."""
