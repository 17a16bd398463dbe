"""QP inverse-dynamics controller (paper Sections III and IV): pure core in core.py, LCM shell in node.py."""
