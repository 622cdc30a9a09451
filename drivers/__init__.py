"""Device drivers and transports of the rig: CAN (python-can, frames defined in one DBC file read
with cantools) and serial (pyserial). A driver converts raw frames or bytes into timestamped
readings in SI units and reports its health; it knows nothing of the simulator and no physics
beyond its sensor's transfer function."""
