"""The parts' geometry: meshes, distance fields, the tight-fit engine and the shape of wires.

Everything the searches measure with: :mod:`.meshes` (loading and checks), :mod:`.sdf` and
:mod:`.mesh_distance` (approximate and exact distances), :mod:`.engine` (the tight-fit engine and
:mod:`.protocol`, the interface the searches use), :mod:`.twists` (how poses move), and
:mod:`.centerline` and :mod:`.loops` (the centre lines and loops of wire-like parts).
"""
