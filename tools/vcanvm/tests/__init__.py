"""vcan-vm's own tests: python-can and the kernel's SocketCAN on the vcan0 it provides
(``test_socketcan``, marked ``vcan``), and the runner itself on the host (``test_runner``)."""
