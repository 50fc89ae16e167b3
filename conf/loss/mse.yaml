# Mean squared error on normalised targets (SPEC section 6). No options.
name: mse
