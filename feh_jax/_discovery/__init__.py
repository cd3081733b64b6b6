"""Discovery beyond the library (the `discover` stage of [`feh_jax.diagnose`][]).

When the library's best model leaves the records unexplained, a learned tip force
$F_\\theta(w, \\dot w, U, t)$ is added to it and trained through the ODE on the same
features (`learned`); the trained force, sampled along the fitted trajectories, is
regressed sparsely on a library of closed-form terms (`sparse`); each chosen term becomes
an effect (`closed_form`), refitted through the ODE with its uncertainty and kept only
when significant and improving the fit (`stage`); where that leaves the records
unexplained, the proposal's collinear rivals are refitted alone and the best by BIC taken
(`rivals`).
"""
