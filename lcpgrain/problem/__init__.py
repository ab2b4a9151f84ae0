"""The contact problem of one NSCD time step, as a public, checkable object.

Two forms, as in FCLIB (Acary, Brémond, Huber 2014) and Siconos:

Local form (:class:`ContactProblem`), contacts a = 1..m, unknowns ordered per
contact as (n, t1, t2)::

    u = W r + q,        W = H^T M^-1 H   (3m x 3m, sparse 3x3 blocks)
    r_a + c_a e_n in K_mu_a,  u_hat_a in K_mu_a*,  (r_a + c_a e_n) . u_hat_a = 0
    u_hat_a = u_a + mu_a ||u_t,a|| e_n          (De Saxcé's modified velocity)

Global form (:class:`GlobalContactProblem`), n degrees of freedom::

    M v = f + H r,      u = H^T v + w

which condenses to the local form with W = H^T M^-1 H, q = H^T M^-1 f + w,
computed here without a dense inverse of M.

Units: r is an impulse (N s), u a velocity (m/s), W in m/(N s^2)... i.e. 1/kg,
q in m/s, cohesion c an impulse (N s): c = C_n S h for a bond of strength C_n (Pa)
carrying the area S (m^2) over the step h (s).
"""
from lcpgrain.problem._fields import ProblemError
from lcpgrain.problem.global_ import GlobalContactProblem
from lcpgrain.problem.local import BlockStructure, BodyForm, ContactProblem, rigid_node_minv

__all__ = ["ProblemError", "ContactProblem", "GlobalContactProblem", "BlockStructure", "BodyForm", "rigid_node_minv"]
