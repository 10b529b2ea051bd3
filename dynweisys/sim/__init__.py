"""The plant: "the real loader" that the estimator is tested against (DESIGN §6).

Estimator and calibration code never import this package (the wall, DESIGN §6); ground truth
leaves it only through the separate truth file.

Modules
-------
``hydraulics``
    Valve, pump, return line (fig. 4.7), chamber pressures, line pressure drop (A.19, A.22),
    leakage (A.6), oil viscosity; hydraulic spring stiffness.
``friction``
    LuGre seal friction with pressure-dependent levels (2.9.4.2, 4.1.2), Stribeck, asymmetric
    rod seal, settling; bearing friction (A.9).
``sensors``
    IMU and pressure-sensor models (noise, bias, scale, misalignment, CAN lag, dgy,
    saturation, quantisation, dropped frames) (2.5, 3.5, 3.6).
``effects``
    ``PlantEffects``: the plant switches of the effects registry :mod:`dynweisys.effects`.
``mechanics``, ``plant``, ``scenarios``
    The MuJoCo multibody plant and the test scenarios that use the components above.
"""
