"""SE(3) maths, IGSO(3), diffusion, equivariant networks and the score model (torch, e3nn; never pydrake)."""
