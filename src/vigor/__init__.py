"""vigor: versatile imitation learning from few demonstrations by matching geometric descriptors.

Layers, top to bottom (imports point downwards only): ``cli`` -> ``experiments`` -> ``methods`` ->
``policy`` / ``discriminator`` -> ``evaluation`` / ``plots`` -> ``demos`` -> ``tasks`` -> ``promp``.
"""

__version__ = "0.1.0"
