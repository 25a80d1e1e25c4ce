"""The hardware path over LCM: the only layer that talks LCM.

- ``station``: the hardware station (``MakeHardwareStation``), the
  simulated station's ports over LCM;
- ``lcm_receiver``: what every receiver shares (latest-bytes buffer,
  decoding with rejections logged and ignored, freshness by wall clock,
  the start-up wait, the LeafSystem base ``LcmReceiver``);
- ``ur_interface``, ``ur_messages``, ``lcmtypes``: drake-ur-driver's command
  and status messages and the systems that send and receive them;
- ``image_decoding``: depth images from ``lcmt_image_array``, decoded in
  Python (docs/design.md 7 says why);
- ``lcm_connection``: the scenario's ``hardware.lcm`` as a ``DrakeLcm``;
- ``sim_driver``: the simulated station served like the real UR driver and
  camera, for end-to-end tests of this path;
- ``realsense``: a RealSense D4xx depth stream published as
  ``lcmt_image_array`` (the ``[realsense]`` extra).
"""
