"""Navigation: frames and the tightly coupled INS/DVL error-state Kalman filter (docs/ekf.md).

Import from the modules (``libeamsnet.nav.ekf``, ``libeamsnet.nav.config``, ...); this package file
stays free of imports.
"""
