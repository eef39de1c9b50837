"""Dispersion campaigns (Monte Carlo) of the in-process loop, ROS-free: ``rvd-mc`` (docs/campaigns.md).

Modules, one job each: :mod:`.spec` (the campaign file), :mod:`.dists` (distributions),
:mod:`.draws` (run i's draw from (seed, i)), :mod:`.runner` (one run; process pool and Dask
engines), :mod:`.store` (the campaign directory, resume), :mod:`.stats` (statistics),
:mod:`.report` (summary.json and the HTML page).
"""
