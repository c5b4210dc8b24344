"""Scale-out: a line's protocol over seeds (``uavrl reproduce``) on a local process pool or Ray.

See ``docs/scaling.md``.
"""
