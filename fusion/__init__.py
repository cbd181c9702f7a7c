"""Estimation core: the closed-loop EKF of Meng, Wang & Han (2014), its
smoothers, multipath separation and mode extraction. Values in, values out:
no devices, files or sockets here.
"""
