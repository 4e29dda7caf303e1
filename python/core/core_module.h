// The parts of the rpgpe._core extension (python/core/): core_module.cc
// defines the module and calls each part's Define* with it.
#ifndef RPGPE_PYTHON_CORE_CORE_MODULE_H_
#define RPGPE_PYTHON_CORE_CORE_MODULE_H_

#include <pybind11/pybind11.h>

namespace rpgpe::python {

// rpgpe._core.Training: the in-process trainer (trainer_binding.cc).
void DefineTrainer(pybind11::module_& m);
// policy_binding.cc: export_inputs, assemble_export, policy files, ExportedPolicy.
void DefinePolicyFile(pybind11::module_& m);

}  // namespace rpgpe::python

#endif  // RPGPE_PYTHON_CORE_CORE_MODULE_H_
