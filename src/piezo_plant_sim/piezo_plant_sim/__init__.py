"""The simulated tube behind a DAQ, as streams and a lifecycle node; the tube models are in ``piezo_model``."""
