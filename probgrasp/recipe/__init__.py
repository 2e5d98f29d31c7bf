"""The recipe of an object's models: data rounds, model fits, the likelihood's calibration on
simulated episodes, and the calibration report, from one declared recipe file."""
