"""Identity and permissions: a world's keystore (CA, one certificate per process) and its access control."""
