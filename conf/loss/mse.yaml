# Mean squared error on normalised targets (docs/reference.md §6). No options.
name: mse
