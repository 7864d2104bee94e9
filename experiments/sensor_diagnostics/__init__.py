"""What each sensor of a built dataset carries about the tool: raw-pixel probes and a small supervised CNN (docs/simulator.md, "Diagnostics")."""
