"""Processor-in-the-loop: the firmware's AVR build in simavr against the SIL plant (docs/pil.md)."""
