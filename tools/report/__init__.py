"""``haptics report`` and what it is made of: scenarios → Table 3 beside the paper, its figures,
the indistinguishability bound, the rendering gap and the known-edges study."""
