"""The operator's tools: the ``flexbridge`` dispatcher and the commands that set a machine up.

config, doctor, certs, router, netem, deploy and the kinematics commands. The top layer:
it may import every other (the console, both sides and common).
"""
