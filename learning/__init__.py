"""The learning side: recordings to LeRobot datasets, the camera, and the policy link.

A dataset is made from the console's recordings; a policy drives the instrument through a
master of its own (:mod:`flexbridge.master.actions`), with the same limits as a surgeon's.
"""
