"""The kernel and plant as they were before the rewrite into named steps (commit 8d559f9), frozen, for comparison only.

That rewrite turned :mod:`daqctl.sim_backend.physics.kernel` into named steps on typed records and
made it faster. This copy of the old code path (one 693-line ``advance()`` on numbered
parameter and state arrays, and the plant that packs them) is kept unchanged so that

* ``tests/unit/sim_backend/physics/test_equivalence.py`` can play the same sequences on both in one
  process and show where the results are bit-identical and how far apart they are elsewhere;
* ``bench/bench_physics.py`` can measure today's real-time factors against this baseline in
  the same process (the machine is shared, so only same-process ratios mean much).

Nothing at runtime imports it (:func:`.run.play_on_plant` of this package is the way in). Do not
edit it; delete the package once nobody needs the comparison.
"""
