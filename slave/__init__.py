"""Slave side: quadrotor plant, adaptive backstepping controllers, virtual point and obstacle potentials."""
