"""Planning-time benchmark of the tree MPC planners (not part of the installed package).

- :mod:`benchmarks.problems` — the recorded planning problems (observation sequences);
- :mod:`benchmarks.record` — re-records them from closed-loop episodes;
- :mod:`benchmarks.reference` — the reference route (CasADi ``Opti`` + default Ipopt,
  rebuilt every cycle) and the tight-tolerance solution the answers are checked against;
- :mod:`benchmarks.bench` — the benchmark itself (``sumo-branch bench``).
"""
