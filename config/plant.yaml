# Overrides of the plant's parameters; docs/parameters.md lists every parameter with its default and range.
# Pass with --params-file. A '/**' section reaches every node, and the controller and the reference read
# the vehicle fields of their nominal model from it, so a change to the car belongs there; what only the
# plant knows (the true friction clutch_mu, the model, the initial speeds) goes under 'plant:'.
# The defaults are the paper's car (Table 1), so this file only names the plant model.
plant:
  ros__parameters:
    plant_model: reduced
