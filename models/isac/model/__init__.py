"""The generative model, inference, planning, expected free energy, policies and the closed loop."""
