"""Dataset adapters: raw files to the common :class:`~cgtp_data.scene.Scene` model."""
