"""Axis-aligned boxes as glTF-ready quads, shared by the scene generators (make_*.py)."""


def box_faces(lo, hi):
    """The six outward faces of the box [lo, hi]: (normal, 4 corners counter-clockwise seen
    from outside), in the order +x, -x, +y, -y, +z, -z."""
    c = lambda x, y, z: (hi[0] if x else lo[0], hi[1] if y else lo[1], hi[2] if z else lo[2])
    return [((1, 0, 0), [c(1,0,0), c(1,1,0), c(1,1,1), c(1,0,1)]),
            ((-1, 0, 0), [c(0,0,0), c(0,0,1), c(0,1,1), c(0,1,0)]),
            ((0, 1, 0), [c(0,1,0), c(0,1,1), c(1,1,1), c(1,1,0)]),
            ((0, -1, 0), [c(0,0,0), c(1,0,0), c(1,0,1), c(0,0,1)]),
            ((0, 0, 1), [c(0,0,1), c(1,0,1), c(1,1,1), c(0,1,1)]),
            ((0, 0, -1), [c(0,0,0), c(0,1,0), c(1,1,0), c(1,0,0)])]
