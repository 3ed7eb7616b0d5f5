"""covplan: plan and fly cooperative surveillance of 3D structures with camera drones.

The pipeline is ``extract`` (structure -> landmarks), ``plan`` (the paper's distributed
coverage algorithm), ``smooth`` (TOPPRA time-parameterization) and ``fly`` (MAVLink).
"""

__version__ = "0.1.0"
