"""State estimation: EKF steps, delay compensation, outlier gating."""

