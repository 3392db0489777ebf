/* FMI 3.0 functions a continuous, event-free block does not support: they exist so
 * that importers binding every symbol can load the library, and return fmi3Error. */
#define MF_EXPORT __attribute__((visibility("default")))
#define MF_STUB(name) MF_EXPORT int name(void) { return 3; /* fmi3Error */ }
MF_STUB(fmi3EnterConfigurationMode) MF_STUB(fmi3ExitConfigurationMode)
MF_STUB(fmi3GetFloat32) MF_STUB(fmi3GetInt8) MF_STUB(fmi3GetUInt8) MF_STUB(fmi3GetInt16) MF_STUB(fmi3GetUInt16)
MF_STUB(fmi3GetInt32) MF_STUB(fmi3GetUInt32) MF_STUB(fmi3GetInt64) MF_STUB(fmi3GetUInt64)
MF_STUB(fmi3GetBoolean) MF_STUB(fmi3GetString) MF_STUB(fmi3GetBinary) MF_STUB(fmi3GetClock)
MF_STUB(fmi3SetFloat32) MF_STUB(fmi3SetInt8) MF_STUB(fmi3SetUInt8) MF_STUB(fmi3SetInt16) MF_STUB(fmi3SetUInt16)
MF_STUB(fmi3SetInt32) MF_STUB(fmi3SetUInt32) MF_STUB(fmi3SetInt64) MF_STUB(fmi3SetUInt64)
MF_STUB(fmi3SetBoolean) MF_STUB(fmi3SetString) MF_STUB(fmi3SetBinary) MF_STUB(fmi3SetClock)
MF_STUB(fmi3GetNumberOfVariableDependencies) MF_STUB(fmi3GetVariableDependencies)
#ifndef MF_FMU_STATE_DEFINED   /* meshflight's fmi3.c defines these; a test fixture linking the stubs may not */
MF_STUB(fmi3GetFMUState) MF_STUB(fmi3SetFMUState) MF_STUB(fmi3FreeFMUState)
#endif
MF_STUB(fmi3GetFMUStateSize) MF_STUB(fmi3SerializedFMUStateSize) MF_STUB(fmi3SerializeFMUState)
MF_STUB(fmi3DeserializeFMUState) MF_STUB(fmi3GetAdjointDerivative) MF_STUB(fmi3EvaluateDiscreteStates)
MF_STUB(fmi3GetIntervalDecimal) MF_STUB(fmi3GetIntervalFraction) MF_STUB(fmi3GetShiftDecimal)
MF_STUB(fmi3GetShiftFraction) MF_STUB(fmi3SetIntervalDecimal) MF_STUB(fmi3SetIntervalFraction)
MF_STUB(fmi3SetShiftDecimal) MF_STUB(fmi3SetShiftFraction) MF_STUB(fmi3GetOutputDerivatives)
MF_STUB(fmi3EnterStepMode) MF_STUB(fmi3ActivateModelPartition) MF_STUB(fmi3InstantiateScheduledExecution)
