"""The plant: "the real loader" that the estimator is tested against (DESIGN §6).

Estimator and calibration code never import this package (the wall, DESIGN §6).

Modules
-------
``hydraulics``
    Valve, pump, return line, chamber pressures, line pressure drop, leakage.
``friction``
    LuGre seal friction with pressure-dependent levels, bearing friction.
``sensors``
    IMU and pressure-sensor models (noise, bias, scale, misalignment, lag, quantisation).
"""
