"""Robot hands: MJCF assets + TOML specs, loading/validation and MJX kinematics."""
