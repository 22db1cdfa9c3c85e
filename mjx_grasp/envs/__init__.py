"""The grasping scene stepped: MJX (env.GraspEnv) and plain MuJoCo (native_env.NativeGraspEnv)
behind one protocol (backends.make_env), the OptLayer action projection over either, and the
gymnasium and brax adapters."""
