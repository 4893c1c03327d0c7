"""The free-flying searches and their shared primitives.

Primitives: :mod:`.sliding` (contact constraints), :mod:`.context` (the engine calls of a sliding
search), :mod:`.result` (the outcome a search returns), :mod:`.tree`, :mod:`.kmeans` and
:mod:`.clearance` (the clearance LP). Searches:
:mod:`.rrt` (the sliding RRT), :mod:`.connect` (RRT-Connect), :mod:`.contact_escape` (the free
motions the contacts allow, followed out: a pull, a screw), :mod:`.wire_threading` (a ring off a
wire), :mod:`.linked` with :mod:`.rides` (linked wire loops); :mod:`.parallel` runs several seeds
at once. :mod:`twinfit_core.freeflying.auto` chooses and chains them.
"""
