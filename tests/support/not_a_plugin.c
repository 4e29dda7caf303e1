/* A shared library that is not an rpgpe plugin (no rpgpe_env_plugin_v1). */
int rpgpe_test_not_a_plugin(void) { return 42; }
