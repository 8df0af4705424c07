"""Software- and processor-in-the-loop: the firmware against a simulated ESA network.

SIL (``exo sil``, docs/sil.md): the firmware's core and SIL HAL compiled natively and
stepped in lockstep with the plant.  ``plant`` (exact discretisation), ``adc`` and
``actuator`` (what the board sees and does) and ``faults`` are independent of the back end
and shared with PIL (``hil.pil``, the AVR binary in simavr).  ``sil_lib`` loads the library,
``lockstep`` runs it, ``compare`` holds it against the designer's own sampled-loop
simulation, ``run`` is one ``exo sil`` run, ``pty_bridge`` exposes the UART as a serial port.
"""
