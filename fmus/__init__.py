"""FMI and SSP interop: FMU export, FmuBlock, SSP read/write."""
