"""OpenCL C sources of the SPE programs (``*.cl``) and the device-side SPE header (``spe.h``)."""
