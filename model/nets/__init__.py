"""The networks: LSS BEV lift, image encoder, target fusion, transformer layers, tokens, SunnyParking (YUKUI) and the baselines, and the model factory."""
