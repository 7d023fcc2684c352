"""datasets_synth"""
