"""The model of the piezo positioning rig, below every other package (pure: numpy, scipy, python-control).

- :mod:`~piezo_model.lti`: linear dynamics (eq. 9, Tables 1-2, model files), ZOH/FOH discretisation;
- :mod:`~piezo_model.amplifiers`, :mod:`~piezo_model.limits`: the amplifiers (eqs. 1-5) and their limits;
- :mod:`~piezo_model.hysteresis`, :mod:`~piezo_model.tube`, :mod:`~piezo_model.sensor`: the simulated tube;
- :mod:`~piezo_model.inverse`: the optimal inverse (eqs. 6-8) and its two-sided FIR;
- :mod:`~piezo_model.drives`, :mod:`~piezo_model.defaults`: the drive -> model map and the shared defaults;
- :mod:`~piezo_model.parameters`: every node's parameter table, as data;
- :mod:`~piezo_model.builders`: parameters -> the objects above.
"""
