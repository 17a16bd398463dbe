"""Joint-PD stand service: the plumbing proof of issue 2 (not the paper's controller)."""
