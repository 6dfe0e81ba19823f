"""Speed against accuracy (docs/design.md#numerics): convergence orders, stability limits,
the float32 floor, and `hopper bench accuracy` (error against cost, Pareto front).

Everything here drives the real engine (:class:`hopper.engine.Simulation`); no
physics is re-implemented.  The measurements and what they mean are written up in
``docs/numerics.md``.

Scenes (all constructed, so that every method integrates the same problem):

- *smooth scene* (:func:`~hopper.accuracy.studies.smooth_scene`): a rhombus of four mutually overlapping
  disks relaxing in free space plus one disk pressed into the temporary floor, under
  gravity; over [0, 2] no contact opens or closes, so the right-hand side is smooth
  and the convergence orders of the integrators show.
- *settled pile* (:func:`~hopper.accuracy.studies.settled_pile`): N disks settled on the temporary floor of
  the hopper (the floor stays), the standard scene for stability limits: the true
  dynamics only decays there, so any growth is the method's.
- *opened pile* (:func:`~hopper.accuracy.bench.opened_piles`): settled piles (one per seed) lifted by
  ``LIFT`` so that no disk touches the floor, then released with the exit open at
  the first step: every method and every dt starts the same flow at t = 0
  (without the lift the floor would act for one step of dt, a dt-dependent
  delay).  Its short trajectory gives the per-trajectory error, its run to the end
  (clog or drain) the statistics.

Modules:

- :mod:`~hopper.accuracy.studies` — the methods, the scenes, and the numerics
  studies (convergence, stability limits, the float32 floor: `hopper bench stability`);
- :mod:`~hopper.accuracy.bench` — `hopper bench accuracy`: every method's error
  and cost on the opened pile, its statistics through :mod:`hopper.analysis.stats`;
- :mod:`~hopper.accuracy.report` — its JSON and chart, with Pareto fronts.
"""
