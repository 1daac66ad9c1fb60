"""Plants this project did not write, behind the SITL's firmware services."""
