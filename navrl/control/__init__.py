"""Optimal control on models of the plants navrl simulates: the models, and iLQR over them.

Imports nothing of navrl but config and errors: the simulators (``navrl.sim``) build the same
plants from the same config, and a test holds the model to the simulation.
"""
