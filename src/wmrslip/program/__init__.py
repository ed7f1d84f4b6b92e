"""The discrete sample step as a straight-line program: the design's laws
Euler-discretised (`step`), the configure-once constants hoisted out of the
per-sample statements (`hoist`), interval bounds on every intermediate
(`ranges`), the exact one-period plant (`plant`) and a compiled NumPy
evaluation of both (`evaluate`). Still symbolic: what the C computes."""
