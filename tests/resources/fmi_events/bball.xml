<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="bball" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
  description="bouncing ball with a state, a time and optional step events (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured" numberOfEventIndicators="1">
  <ModelExchange modelIdentifier="bball" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="3"/>
  <ModelVariables>
    <ScalarVariable name="h" valueReference="0" causality="output" variability="continuous" initial="exact">
      <Real unit="m" start="1"/></ScalarVariable>
    <ScalarVariable name="der(h)" valueReference="1" causality="local" variability="continuous" initial="calculated">
      <Real unit="m/s" derivative="1"/></ScalarVariable>
    <ScalarVariable name="v" valueReference="2" causality="output" variability="continuous" initial="exact">
      <Real unit="m/s" start="0"/></ScalarVariable>
    <ScalarVariable name="der(v)" valueReference="3" causality="local" variability="continuous" initial="calculated">
      <Real unit="m/s2" derivative="3"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s2" start="9.81"/></ScalarVariable>
    <ScalarVariable name="e" valueReference="5" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.8"/></ScalarVariable>
    <ScalarVariable name="t_kick" valueReference="6" causality="parameter" variability="fixed" initial="exact">
      <Real unit="s" start="1e30"/></ScalarVariable>
    <ScalarVariable name="dv" valueReference="7" causality="parameter" variability="fixed" initial="exact">
      <Real unit="m/s" start="0"/></ScalarVariable>
    <ScalarVariable name="step_events" valueReference="8" causality="parameter" variability="fixed" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="n_bounce" valueReference="9" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="n_step" valueReference="10" causality="output" variability="discrete" initial="exact">
      <Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies="1"/>
      <Unknown index="3" dependencies="3"/>
      <Unknown index="10" dependencies=""/>
      <Unknown index="11" dependencies=""/>
    </Outputs>
    <Derivatives>
      <Unknown index="2" dependencies="3"/>
      <Unknown index="4" dependencies=""/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2" dependencies="3"/>
      <Unknown index="4" dependencies="5"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
