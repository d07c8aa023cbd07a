"""World and device simulator: vessel anatomy, guidewire physics, motion models (and later simulated
fluoroscopy and FBG strain)."""
