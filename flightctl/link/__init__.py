"""The radio link to the Crazyflie: the only package that imports cflib (in link.crazyflie)."""
