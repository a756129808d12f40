"""The floor everything stands on: geometry and crops, the coordinate codecs, object records."""
