"""FBG strain to guidewire shape reconstruction."""
