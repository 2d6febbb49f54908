"""Slave side: quadrotor plant, adaptive backstepping, virtual point and obstacle potentials."""
