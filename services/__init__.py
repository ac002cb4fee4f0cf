"""Code the mrcf processes share: mission model, trace format and validator, CLI."""
