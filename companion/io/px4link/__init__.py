"""The PX4 link: one typed interface (:mod:`.protocol`), implemented over MAVSDK
(:mod:`.mavsdk_link`, :mod:`.mavsdk_ingest`, :mod:`.mavsdk_send`, :mod:`.clock`)."""
