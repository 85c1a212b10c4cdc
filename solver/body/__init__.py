"""The bodies the solver moves: the H-Anim humanoid, the four spine models, a user's chain.

- :mod:`solver.body.hanim`: the humanoid's joints, names, limits and masses;
- :mod:`solver.body.spine`: the spine models (uncoupled or coupled, 24 or 8 vertebrae);
- :mod:`solver.body.models`: a humanoid (or isolated spine) with one spine model;
- :mod:`solver.body.adoption`: what each bone of a user's spine chain stands for;
- :mod:`solver.body.scenarios`: the paper's three set-ups as ready-made solvers;
- :mod:`solver.body.data`: the data files (spine ranges, body limits).
"""
