"""The domain: parameter sets, simulations, studies and their statistics, the calibration
workflow (one table of stages), reports and the coordinator that moves calibrations on. It
works on the store (``service.store``) and the API's records (``service.schemas``) and knows
nothing of HTTP."""
