"""Model families beyond DEM. Each module registers a Simulation subclass with
:func:`particlesim.simulation.register_model`; importing this package registers them all."""
