<?xml version="1.0" encoding="UTF-8"?>
<edges><edge id="hw" from="hw_start" to="hw_end" priority="3" numLanes="3" speed="25.0" width="3.2" spreadType="center"><lane index="0" speed="25.0"/><lane index="1" speed="25.0"/><lane index="2" speed="36.0"/></edge></edges>
