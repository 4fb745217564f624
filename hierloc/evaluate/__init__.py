"""hierloc.evaluate: the evaluations users run, each reproducing a figure of the seeds.

* :mod:`.sweep`: the occlusion sweep of Štivec et al. Sec. 3.2 (Fig. 15, 16, 17), all four methods;
* :mod:`.kidnapped`: the kidnapped-robot protocol (Štivec et al. Sec. 3.2, with the Bayesian layer);
* :mod:`.layout`: hierarchical against flat layout timing (Štivec et al. Sec. 2.3, Fig. 9);
* :mod:`.homing`: point-to-point navigation of Jogan et al. Sec. 4 (Fig. 5) in the simulator;
* :mod:`.executor`: one executor (local processes or Dask) for every sweep;
* :mod:`.report`, :mod:`.demo`, :mod:`.cli`: reports, the demo behind ``make demo``, commands.
"""
