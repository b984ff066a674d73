"""Parse -> compile -> run -> report: the emulator's stages, one module each."""
