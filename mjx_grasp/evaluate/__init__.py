"""What a trained policy does: the evaluation protocol, the NumPy policy, perturbations, the
scripted controller, rendering and plots."""
