"""The user study: protocol, grasp-pose feedback, study folder, report, CLI.

Its simulated participants are operators: `teleop.operators.participant`.
"""
