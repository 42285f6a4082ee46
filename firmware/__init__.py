"""The reference firmware's C sources, installed with the package as ``twabr_drake.firmware``
(no Python here: ``twabr_drake.hardware.firmware_core`` and ``mcu`` compile these files)."""
