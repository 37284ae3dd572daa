"""Robot description files, installed as the data package ``fara_gym.urdf``."""
