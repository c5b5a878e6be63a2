"""Scale-out of the offline chain on a Ray cluster (``--cluster local|auto|ray://HOST:PORT``).

Nothing here imports Ray at module level: the tools import this package only when ``--cluster``
is given, and Ray is the optional ``[cluster]`` extra. See docs/cluster.md.

* :mod:`.connect`: parse the address, connect (or start a local instance), one-line errors;
* :mod:`.dispatch`: one actor per worker, items in, ``(index, result)`` out, lost workers' items
  retried on others;
* :mod:`.files`: small input files (model directory, scene, NMPC settings) sent once per node.
"""
