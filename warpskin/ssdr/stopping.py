"""When the free-bone solve stops: defaults shared by the solver and the jobs that describe it
(:class:`warpskin.pipeline.DecomposeJob`), in a module of their own so that reading them
imports no Warp (a command forks its helper process before Warp is imported).

A round that lowers the squared error by less than ``TOLERANCE`` of it ends the run (on the
20 shared runs, 4 sequences x 10-100 bones, after 21-45 rounds:
benchmarks/results/cpu_stopping); ``ROUND_CAP`` only bounds a run that keeps gaining. The
rest fit starts at ``REST_FROM`` (or at the tolerance, if sooner).
"""

ROUND_CAP = 100
TOLERANCE = 1e-2
REST_FROM = 20
