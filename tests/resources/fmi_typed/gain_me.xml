<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="gain_me" guid="{9c1d2e3f-4a5b-4c6d-8e7f-00112233aabb}"
  description="ME lag with a discrete Integer gain input (meshflight test fixture)"
  generationTool="meshflight tests" variableNamingConvention="structured" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="gain_me" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous" initial="exact">
      <Real start="0.5"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local" variability="continuous" initial="calculated">
      <Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous" initial="calculated">
      <Real/></ScalarVariable>
    <ScalarVariable name="k" valueReference="0" causality="input" variability="discrete">
      <Integer start="1"/></ScalarVariable>
    <ScalarVariable name="m" valueReference="1" causality="output" variability="discrete" initial="calculated">
      <Integer/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="4" dependencies="1"/>
      <Unknown index="6" dependencies="5"/>
    </Outputs>
    <Derivatives>
      <Unknown index="2" dependencies="1 3 5"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2" dependencies="1 3 5"/>
      <Unknown index="4" dependencies="1"/>
      <Unknown index="6" dependencies="5"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
