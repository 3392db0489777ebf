<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="bball3" instantiationToken="{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
  description="bouncing ball with a state, a time and optional step events, FMI 3 (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured">
  <ModelExchange modelIdentifier="bball3" canGetAndSetFMUState="false" canSerializeFMUState="false"/>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="3"/>
  <ModelVariables>
    <Float64 name="time" valueReference="100" causality="independent" variability="continuous" unit="s"/>
    <Float64 name="h" valueReference="0" causality="output" variability="continuous" initial="exact" start="1" unit="m"/>
    <Float64 name="der(h)" valueReference="1" causality="local" variability="continuous" derivative="0" unit="m/s"/>
    <Float64 name="v" valueReference="2" causality="output" variability="continuous" initial="exact" start="0" unit="m/s"/>
    <Float64 name="der(v)" valueReference="3" causality="local" variability="continuous" derivative="2" unit="m/s2"/>
    <Float64 name="g" valueReference="4" causality="parameter" variability="fixed" start="9.81" unit="m/s2"/>
    <Float64 name="e" valueReference="5" causality="parameter" variability="fixed" start="0.8"/>
    <Float64 name="t_kick" valueReference="6" causality="parameter" variability="fixed" start="1e30" unit="s"/>
    <Float64 name="dv" valueReference="7" causality="parameter" variability="fixed" start="0" unit="m/s"/>
    <Float64 name="step_events" valueReference="8" causality="parameter" variability="fixed" start="0"/>
    <Float64 name="n_bounce" valueReference="9" causality="output" variability="discrete" initial="exact" start="0"/>
    <Float64 name="n_step" valueReference="10" causality="output" variability="discrete" initial="exact" start="0"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="0"/>
    <Output valueReference="2"/>
    <Output valueReference="9" dependencies=""/>
    <Output valueReference="10" dependencies=""/>
    <ContinuousStateDerivative valueReference="1"/>
    <ContinuousStateDerivative valueReference="3"/>
    <InitialUnknown valueReference="1"/>
    <InitialUnknown valueReference="3"/>
    <EventIndicator valueReference="0"/>
  </ModelStructure>
</fmiModelDescription>
