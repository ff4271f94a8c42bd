"""The baselines ``offboard compare`` flies beside the paper's controller, each after its
reference (cited in its module) and behind the same interface (``offboard.control.base``):
``euler_ftsmc`` (the paper's Figure 7 comparison), ``px4_cascade`` (PX4's three loops, built
from ``offboard.control.px4_loops``, PX4's loops as blocks, which the bundled PX4 flies too),
``geometric`` (Lee et al. 2010; Goodarzi et al. 2013) and ``indi`` (Smeur et al. 2016; Tal &
Karaman 2021).
"""
