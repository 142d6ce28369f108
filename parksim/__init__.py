"""parksim."""
