"""Pure-Python core of the piezo tube simulator: PI hysteresis, tube dynamics, inductive sensor."""
