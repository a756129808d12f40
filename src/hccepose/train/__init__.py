"""Training one network for one object: the loop, validation, schedule, distributed set-up and logs."""
