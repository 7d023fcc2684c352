"""hullsplat: relighting captured, moving objects with the live light of another place.

The repository's folders install as sub-packages of this one (``pyproject.toml``'s
``package-dir``): ``hullsplat.hull`` (visual hull, captures), ``hullsplat.splat`` (surfels and
splatting), ``hullsplat.lighting`` (probes, samplers, shading), ``hullsplat.datasets_synth``
(the synthetic capture generator) and ``hullsplat.tools`` (pipeline, command line, benches).
"""

__version__ = "0.1.0"
