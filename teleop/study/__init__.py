"""The user study: protocol, simulated participants, grasp-pose feedback, study folder, report, CLI."""
