"""ROSflight firmware in the loop: the offset contract inside ROSflight, its
MAVLink dialect extension and the software-in-the-loop board (README.md)."""
