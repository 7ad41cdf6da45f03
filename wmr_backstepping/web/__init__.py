"""The web planner's page (static files) and its ROS-free protocol and server."""
