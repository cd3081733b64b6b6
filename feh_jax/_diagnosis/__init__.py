"""The stages of [`feh_jax.diagnose`][], one module each, in the order they run.

- `settings`: the checked arguments (`Setup`) and the candidates;
- `measure`: stage 1, the records' signature and scatter (`Data`), and the located
  disagreement of the calibrated starting model (`Disagreement`);
- `propose`: stage 2, the candidates and where their fits start (`Proposal`);
- `rounds`: stage 3, one round's fits, the current model beside every candidate
  (`RoundStart` to `RoundFits`);
- `judge`: stage 4, the scores and the effect named (`RoundFits` to `Round`);
- `checks`: stage 5, the swap and backward checks (`Checked`);
- `report`: stage 6, the verdict and the [`Diagnosis`][] with its JSON text.

Below them, `lanes` holds the batched-fit machinery (the residuals of a campaign, one
batched Levenberg-Marquardt solve) and `context` what the stages after the proposal share.
The coordinates of the fitted parameters are the library's one map, a
`feh_jax._coordinates.Chart`; the records' simulation and its failure rule are
`feh_jax._fit`'s. Each stage reads only the records it is given, so a new stage is a
function of those records.
"""
