"""FMU tools beside the path: building the design-study plants as FMUs, describing an FMU file.

The FMU block and its archive cache live in the block library (``blocks/fmu.py``,
``blocks/fmu_archive.py``), which the runner never lets import it.
"""
