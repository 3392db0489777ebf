<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="switch" guid="{5d1b7e3a-0c55-4f0e-9a51-3c0ffee0d0a1}"
  description="stateless switch with a time-dependent event indicator (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured" numberOfEventIndicators="1">
  <ModelExchange modelIdentifier="switch" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <DefaultExperiment startTime="0" stopTime="1"/>
  <ModelVariables>
    <ScalarVariable name="t_sw" valueReference="0" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.1234567"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="n_events" valueReference="2" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="n_steps" valueReference="3" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="t_event" valueReference="4" causality="output" variability="discrete" initial="exact">
      <Real start="-1"/></ScalarVariable>
    <ScalarVariable name="step_events" valueReference="5" causality="parameter" variability="fixed" initial="exact">
      <Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="2" dependencies=""/>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
