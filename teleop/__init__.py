"""The interactive semi-autonomous runtime (CPU MuJoCo): policy, autonomy modes, devices.

It imports `mjx_peg` and the checkpoint loader (`train.checkpoint`), never the training loop.
"""
