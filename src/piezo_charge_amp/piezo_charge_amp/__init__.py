"""The amplifier emulation as a stream and a lifecycle node; the amplifier models are in ``piezo_model.amplifiers``."""
