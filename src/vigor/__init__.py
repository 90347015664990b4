"""vigor: versatile imitation learning from few demonstrations by matching geometric descriptors.

Layers, top to bottom (imports point downwards only; ``lint-imports`` checks it): ``cli`` -> ``runner``
-> ``methods`` -> ``evaluation`` -> ``demos`` / ``runs`` -> ``tasks`` -> ``policy`` / ``discriminator`` /
``plots`` / ``promp`` -> ``config`` / ``optim`` -> ``runtime`` / ``errors`` / ``names``.
"""

__version__ = "0.1.0"
