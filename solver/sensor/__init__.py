"""The sensor: the camera model and its derivatives, undistortion of images, target centring."""
