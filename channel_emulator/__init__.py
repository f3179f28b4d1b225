"""channel_emulator."""
