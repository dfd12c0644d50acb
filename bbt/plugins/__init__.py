"""The built-in plugins: planners, models, chance evaluators and sensors (steering
backends live in the top-level :mod:`steering` package and register into the same
mechanism).

Importing this package registers them by dotted path, so nothing heavy is imported until
a plugin is asked for by name.
"""

from bbt.base.registry import CHANCE, MODELS, PLANNERS, SENSORS

for _name, _path in (("bbt", "bbt.plugins.planners.bbt:BBT"),
                     ("rrbt", "bbt.plugins.planners.rrbt:RRBT"),
                     ("informed", "bbt.plugins.planners.informed:InformedBBT")):
    PLANNERS.register(_name, _path, replace=True)

for _name, _path in (("double_integrator", "bbt.plugins.models.linear:double_integrator"),
                     ("single_integrator", "bbt.plugins.models.linear:single_integrator"),
                     ("dubins", "bbt.plugins.models.dubins:DubinsModel"),
                     ("symbolic", "bbt.plugins.models.symbolic:SymbolicModel")):
    MODELS.register(_name, _path, replace=True)

for _name, _path in (("monte_carlo", "bbt.plugins.chance:MonteCarloChance"),
                     ("gaussian_bound", "bbt.plugins.chance:GaussianBoundChance")):
    CHANCE.register(_name, _path, replace=True)

for _name, _path in (("gps_regions", "bbt.plugins.sensors:GPSRegions"),
                     ("full_state", "bbt.plugins.sensors:FullState"),
                     ("landmarks", "bbt.plugins.sensors:Landmarks"),
                     ("symbolic", "bbt.plugins.sensors:SymbolicSensor")):
    SENSORS.register(_name, _path, replace=True)
