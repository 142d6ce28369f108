"""The expert at the wheel: human-like driver profiles, their route planning, the hands-and-feet controller and the episode runner."""
