# Total-variation-weighted MSE (the paper's TV-WeightMSE, docs/reference.md §6); formula in motorsweep.losses.tv_mse.
# floor: 0 and normalise: false give the paper's raw formula.
name: tv_mse
# Lower bound of a window's TV weight, in normalised target units (targets span (-1, 1)):
# keeps flat (steady-state) windows in the loss, which the raw formula weights 0.
floor: 0.01
# Divide the weights by their batch mean (detached), so the loss has mse's scale and the same
# learning rate works for both losses.
normalise: true
# Normalise each output channel's weights by their own mean: a multi-output model (target=all) then
# weighs its targets as mse does, and the TV weighting acts within each target (a one-target model is
# the same either way). false: normalised over samples and targets together, as the formula reads.
per_target: false
