"""State estimation: the vehicle's Kalman filter and the platform's predictor (filterpy)."""
